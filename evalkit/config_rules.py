"""The range-check table: each key the command line or the Python API can set, its valid values,
and the checks of a value and of a command-line ``key=value`` against it.

Imports neither torch, numpy nor omegaconf: the CLI checks its arguments with this table before
Hydra starts. :func:`evalkit.config.validate` checks a composed config and a resolved protocol
against it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from evalkit.errors import ValueRangeError

MIN_RENDER_SIZE = 16
"""Smallest render width, height or protocol render size (pixels): one ViT patch. Smaller frames
carry no usable image (``render.width=7`` is a typo, not a setting); tests render at 64."""
MAX_RENDER_SIZE = 4096
"""Largest render width, height or protocol render size (pixels)."""
MAX_SEED = 2**31 - 1
"""Largest run seed: episode seeds add the episode index (and the epoch), and must stay inside the
32-bit seed range of the simulators' and NumPy's legacy generators."""


@dataclass(frozen=True)
class Rule:
    """The valid values of one key: a type and an inclusive range (``low_open``: ``low`` excluded)."""

    kind: str  # "int" or "float"
    low: float | None = None
    high: float | None = None
    nullable: bool = False
    low_open: bool = False

    def describe(self) -> str:
        """The valid range in words, e.g. ``an integer >= 1`` or ``a number in (0, 1]``."""
        def num(x: float) -> str:
            return str(int(x)) if float(x).is_integer() else f"{x:g}"

        what = "an integer" if self.kind == "int" else "a number"
        if self.low is not None and self.high is not None:
            text = f"{what} in {'(' if self.low_open else '['}{num(self.low)}, {num(self.high)}]"
        elif self.low is not None:
            text = f"{what} {'>' if self.low_open else '>='} {num(self.low)}"
        elif self.high is not None:
            text = f"{what} <= {num(self.high)}"
        else:
            text = what
        return text + (" or null" if self.nullable else "")

    def check(self, key: str, value: Any) -> None:
        """Raise :class:`~evalkit.errors.ValueRangeError` naming ``key`` unless ``value`` is valid."""
        if value is None and self.nullable:
            return
        ok = isinstance(value, int) and not isinstance(value, bool)
        if self.kind == "float":
            ok = (ok or isinstance(value, float)) and math.isfinite(value)
        if ok and self.low is not None:
            ok = value > self.low if self.low_open else value >= self.low
        if ok and self.high is not None:
            ok = value <= self.high
        if not ok:
            raise ValueRangeError(key, value, self.describe())


RULES: dict[str, Rule] = {
    "seed": Rule("int", 0, MAX_SEED),
    "n": Rule("int", 1, nullable=True),  # demos: episodes to record
    "num_envs": Rule("int", 1, nullable=True),
    "num_workers": Rule("int", 0, nullable=True),
    "render.width": Rule("int", MIN_RENDER_SIZE, MAX_RENDER_SIZE, nullable=True),
    "render.height": Rule("int", MIN_RENDER_SIZE, MAX_RENDER_SIZE, nullable=True),
    "render.offsamples": Rule("int", 0),
    "video.episodes": Rule("int", 1),
    "video.fps": Rule("int", 1),
    "protocol.demos": Rule("int", 1),
    "protocol.render_size": Rule("int", MIN_RENDER_SIZE, MAX_RENDER_SIZE),
    "protocol.crop_pct": Rule("float", 0, 1, low_open=True),
    "protocol.demo_noise": Rule("float", 0, 1),
    "protocol.demo_noise_corr": Rule("float", 0, 0.99),
    "protocol.demo_max_steps": Rule("int", 1, nullable=True),
    "protocol.train.length": Rule("int", 1),
    "protocol.train.batch_size": Rule("int", 1),
    "protocol.train.lr": Rule("float", 0, low_open=True),
    "protocol.train.weight_decay": Rule("float", 0),
    "protocol.train.eval_every": Rule("int", 0),
    "protocol.train.eval_offset": Rule("int", 0),
    "protocol.eval.episodes": Rule("int", 1),
    "protocol.eval.max_steps": Rule("int", 1, nullable=True),
}
"""Dotted key (as on the command line) -> its valid values. The one table
:func:`evalkit.config.validate` and the CLI's check of ``key=value`` arguments
(:func:`check_override`) read."""

_ABSENT = object()


def _lookup(node: Any, key: str) -> Any:
    for part in key.split("."):  # a DictConfig is a Mapping too
        if not isinstance(node, Mapping) or part not in node:
            return _ABSENT
        node = node[part]
    return node


_INT = re.compile(r"[+-]?\d[\d_]*")


def parse_override_value(text: str) -> list[Any]:
    """The value(s) of a command-line ``key=value`` as Hydra reads them (``1.5``: float; ``abc``:
    string; ``null``: None; ``a,b``: a sweep of two). Lists, dicts and sweep functions
    (``[..]``, ``{..}``, ``range(..)``) give ``[]``: they are checked once composed."""
    text = text.strip()
    if any(c in text for c in "[]{}()$"):
        return []
    out: list[Any] = []
    for item in text.split(","):
        item = item.strip()
        if len(item) >= 2 and item[0] == item[-1] and item[0] in "'\"":
            out.append(item[1:-1])
        elif item.lower() == "null":
            out.append(None)
        elif item.lower() in ("true", "false"):
            out.append(item.lower() == "true")
        elif _INT.fullmatch(item):
            out.append(int(item))
        else:
            try:
                out.append(float(item))
            except ValueError:
                out.append(item)
    return out


def check_override(key: str, text: str) -> None:
    """Range-check one command-line ``key=value`` (every value of a sweep) against :data:`RULES`.

    Raises:
        ValueRangeError: the value is not valid for ``key``.
    """
    rule = RULES.get(key)
    if rule is None:
        return
    for value in parse_override_value(text):
        rule.check(key, value)
