"""How many Franka Kitchen resets leave the door handle's bar out of the arm's reach, and how the expert does.

Usage (from the repository root)::

    .venv/bin/python scripts/kitchen_reach.py [--task ldoor_open] [--seeds 8000-8199] [--expert]

For every reset seed it prints the desk shift and :func:`hook_reach_error`: how close (m) any arm
configuration brings the fingertips to the hook script's point behind the handle's bar. At or above
``REACH_TOLERANCE`` no strategy that starts behind the bar can work from that reset. With ``--expert``
it also runs the suite's expert (the planning expert, ~1 s per ldoor_open episode on 2 cores) and
prints its success on the resets in reach and on the others. This is how the README's reach figures
for ldoor_open were measured. Nothing is rendered.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def parse_seeds(text: str) -> list[int]:
    """``"8000-8199"`` or ``"1,5,9"`` (or a mix) -> a list of seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    return seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="ldoor_open", choices=("ldoor_open", "micro_open"))
    parser.add_argument("--seeds", default="8000-8199", help="reset seeds: 8000-8199 or 1,5,9")
    parser.add_argument("--expert", action="store_true", help="also run the suite's expert on each reset")
    args = parser.parse_args()

    from evalkit.demos import record_episode
    from evalkit.envs.franka_kitchen import FrankaKitchenSuite
    from evalkit.policies.experts.franka_kitchen import REACH_TOLERANCE, hook_reach_error

    suite = FrankaKitchenSuite()
    env = suite.make_env(args.task)
    expert = suite.make_expert(args.task) if args.expert else None
    seeds = parse_seeds(args.seeds)
    rows = []
    t0 = time.perf_counter()
    for seed in seeds:
        env.reset(seed)
        shift, error = env.desk_shift.copy(), hook_reach_error(env, args.task)
        success = None
        if expert is not None:
            success = bool(suite.keep_demo(record_episode(suite, env, expert, args.task, seed).metrics))
        rows.append((seed, error >= REACH_TOLERANCE, success))
        print(f"{seed} desk shift {np.round(shift, 3)} reach error {100 * error:.1f} cm "
              f"{'OUT OF REACH' if rows[-1][1] else 'in reach'}"
              + ("" if success is None else f", expert {'success' if success else 'failure'}"), flush=True)
    out = [r for r in rows if r[1]]
    print(f"\n{args.task}, seeds {args.seeds}: {len(out)} of {len(rows)} resets out of reach "
          f"({100 * len(out) / len(rows):.1f}%; reach error >= {100 * REACH_TOLERANCE:.1f} cm) "
          f"in {time.perf_counter() - t0:.0f} s")
    if expert is not None:
        wins = [r for r in rows if r[2]]
        reach = [r for r in rows if not r[1]]
        print(f"expert {expert.name}: {len(wins)} of {len(rows)} ({100 * len(wins) / len(rows):.1f}%); "
              f"{sum(r[2] for r in reach)} of the {len(reach)} in reach, {sum(r[2] for r in out)} of the "
              f"{len(out)} out of reach")


if __name__ == "__main__":
    main()
