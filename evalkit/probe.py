"""``python -m evalkit probe``: a rollout-free measure of a frozen representation.

A ridge-regression probe goes from a backbone's embedding of each demo frame to the task's
low-dimensional state at that frame: the suite's own observation (:meth:`TaskEnv.observation`,
what the state oracle reads: robot and object positions, joint angles), read from the stored
simulator states. The demo episodes (the expert's, as ``run`` records them; embeddings from the
same cache) are split by episode:

- the last ``probe.holdout`` of them (by seed) are held out for the score;
- of the others, the last ``probe.val`` pick the regulariser from ``probe.lambdas`` (the best
  validation R²), and the probe is then fitted on all of them in closed form.

Inputs are standardised with the training frames' mean and standard deviation, and so are the
targets, so every state dimension weighs the same; dimensions constant over the training
frames (padding, fixed goals) are dropped. The score is the out-of-sample R² on the held-out
frames (against the training frames' mean), averaged over the state dimensions, with a 95% percentile interval from ``probe.bootstrap`` resamples of the
held-out *episodes* (frames of one episode are not independent). Once the embeddings are cached
it takes seconds, so checkpoints can be screened before paying for rollouts.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from evalkit.errors import EvalkitError, ValueRangeError

log = logging.getLogger(__name__)

PROBE_SCHEMA = 1
PROBE_TARGET_VERSION = 2
"""Part of a probe's benchmark id, bumped when a suite's observation (the target) changes (2: Franka
Kitchen's is the original ``-v3`` envs' keys, state oracle v4), so records of other targets differ."""
MIN_STD = 1e-6
"""Inputs and targets whose standard deviation over the training frames is at most this are left out:
the solver noise of a resting object (velocities ~1e-9) would otherwise be standardised into signal."""


@dataclass(frozen=True)
class ProbeSettings:
    """``probe.*``: the split, the regulariser grid and the interval (see the module docstring)."""

    holdout: float = 0.2
    val: float = 0.25
    lambdas: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)
    bootstrap: int = 1000

    def check(self) -> "ProbeSettings":
        for key in ("holdout", "val"):
            v = getattr(self, key)
            if not 0 < v < 1:
                raise ValueRangeError(f"probe.{key}", v, "a fraction strictly between 0 and 1")
        if not self.lambdas or any(not (lam > 0 and np.isfinite(lam)) for lam in self.lambdas):
            raise ValueRangeError("probe.lambdas", list(self.lambdas), "a non-empty list of positive numbers")
        if self.bootstrap < 100:
            raise ValueRangeError("probe.bootstrap", self.bootstrap, "an integer >= 100")
        return self


@dataclass
class ProbeFit:
    """A fitted probe: standardisation, weights and the dimensions it predicts."""

    x_mean: np.ndarray
    x_std: np.ndarray  # inf for the inputs left out
    y_mean: np.ndarray
    y_std: np.ndarray
    dims: np.ndarray  # indices of the target dimensions kept
    weights: np.ndarray  # [D + 1, K]: the last row is the intercept
    lam: float

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Standardised predictions ``[N, K]`` of the kept target dimensions."""
        z = (x - self.x_mean) / self.x_std
        return z @ self.weights[:-1] + self.weights[-1]

    def standardise(self, y: np.ndarray) -> np.ndarray:
        return (y[:, self.dims] - self.y_mean) / self.y_std


def fit_ridge(x: np.ndarray, y: np.ndarray, lam: float) -> ProbeFit:
    """Closed-form ridge from ``x [N, D]`` to ``y [N, K]``: minimises ``|Z W + b - Y|^2 / N + lam |W|^2``
    on standardised inputs ``Z`` and targets ``Y`` (the intercept is not penalised)."""
    x = x.astype(np.float64)
    y = y.astype(np.float64)
    x_mean, x_std = x.mean(0), x.std(0)
    x_std = np.where(x_std > MIN_STD, x_std, np.inf)  # a (near-)constant input is left out: z = 0
    y_std_all = y.std(0)
    dims = np.flatnonzero(y_std_all > MIN_STD)
    if dims.size == 0:
        raise EvalkitError("probe: every state dimension is constant over the training frames; nothing to predict")
    y_mean, y_std = y[:, dims].mean(0), y_std_all[dims]
    z = (x - x_mean) / x_std
    t = (y[:, dims] - y_mean) / y_std
    n, d = z.shape
    gram = z.T @ z / n + lam * np.eye(d)  # inputs are centred: the intercept is the targets' mean, 0
    w = np.linalg.solve(gram, z.T @ t / n)
    return ProbeFit(x_mean, x_std, y_mean, y_std, dims, np.vstack([w, np.zeros((1, len(dims)))]), lam)


def r2(fit: ProbeFit, xs: Sequence[np.ndarray], ys: Sequence[np.ndarray]) -> float:
    """Out-of-sample R² of ``fit`` over the frames of the episodes ``xs``/``ys``, averaged over the kept
    dimensions: ``1 - sum (y - p)^2 / sum (y - m)^2`` per dimension, with ``m`` the *training* frames'
    mean. Against the training mean, a dimension that barely moves within the held-out episodes
    (an object that stays put in each) still has a meaningful score."""
    x, y = np.concatenate(xs), np.concatenate(ys)
    t = fit.standardise(y.astype(np.float64))  # the training mean is 0 here
    p = fit.predict(x.astype(np.float64))
    sse = ((t - p) ** 2).sum(0)
    sst = (t ** 2).sum(0)
    ok = sst > 1e-12  # a dimension held exactly at the training mean has no R²
    if not ok.any():
        raise EvalkitError("probe: every state dimension sits at its training mean over the held-out frames")
    return float(np.mean(1.0 - sse[ok] / sst[ok]))


@dataclass
class ProbeResult:
    """The score of one probe."""

    r2: float
    low: float
    high: float
    lam: float
    validation: dict[str, float]  # R² on the validation episodes per regulariser
    train_episodes: int
    test_episodes: int
    frames: int
    dims: int


def split(n: int, settings: ProbeSettings) -> tuple[list[int], list[int], list[int]]:
    """Episode indices (fit, validation, test): the last ``holdout`` held out, then the last ``val``
    of the rest for the regulariser; each part has at least one episode, the test at least two."""
    n_test = max(2, int(round(settings.holdout * n)))
    n_val = max(1, int(round(settings.val * (n - n_test))))
    if n - n_test - n_val < 1:
        raise EvalkitError(f"probe: {n} demo episodes cannot be split into fit, validation and two held-out "
                           f"episodes; use more demos (protocol.demos=<n>, at least 4)")
    idx = list(range(n))
    return idx[: n - n_test - n_val], idx[n - n_test - n_val : n - n_test], idx[n - n_test :]


def probe(embeddings: Sequence[np.ndarray], states: Sequence[np.ndarray], settings: ProbeSettings,
          seed: int = 0) -> ProbeResult:
    """Fit and score a probe from per-episode embeddings ``[T, D]`` to per-episode states ``[T, K]``."""
    settings.check()
    fit_i, val_i, test_i = split(len(embeddings), settings)
    pick = lambda arrays, ids: [arrays[i] for i in ids]  # noqa: E731
    scores = {}
    for lam in settings.lambdas:
        f = fit_ridge(np.concatenate(pick(embeddings, fit_i)), np.concatenate(pick(states, fit_i)), lam)
        scores[f"{lam:g}"] = r2(f, pick(embeddings, val_i), pick(states, val_i))
    lam = float(max(settings.lambdas, key=lambda v: (scores[f"{v:g}"], v)))  # a tie: the stronger regulariser
    train = fit_i + val_i
    final = fit_ridge(np.concatenate(pick(embeddings, train)), np.concatenate(pick(states, train)), lam)
    score = r2(final, pick(embeddings, test_i), pick(states, test_i))
    rng = np.random.default_rng(seed)
    boots = []
    for _ in range(settings.bootstrap):  # resample held-out episodes, not frames
        ids = [test_i[j] for j in rng.integers(0, len(test_i), len(test_i))]
        try:
            boots.append(r2(final, pick(embeddings, ids), pick(states, ids)))
        except EvalkitError:  # a resample of one repeated, motionless episode: no R²
            continue
    low, high = (np.percentile(boots, [2.5, 97.5]) if boots else (score, score))
    return ProbeResult(score, float(low), float(high), lam, scores, len(train), len(test_i),
                       int(sum(len(e) for e in embeddings)), int(len(final.dims)))


def probe_settings(cfg: Any) -> ProbeSettings:
    """``probe.*`` of a composed config, checked."""
    node = dict(cfg.get("probe") or {})
    lambdas = tuple(float(v) for v in node.get("lambdas", ProbeSettings.lambdas))
    return ProbeSettings(holdout=float(node.get("holdout", ProbeSettings.holdout)),
                         val=float(node.get("val", ProbeSettings.val)), lambdas=lambdas,
                         bootstrap=int(node.get("bootstrap", ProbeSettings.bootstrap))).check()


def probe_path(results_dir: Path, cell: dict[str, Any]) -> Path:
    """Where the probe record of ``cell`` goes: ``<results_dir>/probes/<suite>__<task>__...__<hash>.json``."""
    from evalkit.fileio import stable_hash
    from evalkit.paths import inside

    name = "__".join(str(cell[k]) for k in ("suite", "task", "camera", "backbone", "protocol"))
    return inside(Path(results_dir) / "probes", f"{name}__probe__{stable_hash(cell, 12)}.json", what="probe record")


def run_probe(spec: Any, settings: ProbeSettings) -> dict[str, Any]:
    """Probe one cell (a :class:`~evalkit.runner.CellSpec`): demos, embeddings, states, the fit; write
    and return its record (an existing record of the same cell is reused unless ``spec.force``)."""
    from evalkit.cache import EmbeddingCache
    from evalkit.demos import DemoNoise, ensure_demos
    from evalkit.fileio import atomic_write_json
    from evalkit.demo_data import demo_embeddings, demo_state_observations
    from evalkit.entries import require_finite
    from evalkit.records import git_sha, load_record, machine_facts, package_versions
    from evalkit.runner import peak_rss_mib

    if spec.demos_path:
        raise EvalkitError("probe reads the simulator states of evalkit's own demos; drop demos_path=")
    cell = {**{k: v for k, v in spec.cell().items() if k != "seed"}, "probe": settings.__dict__}
    path = probe_path(spec.results_dir, cell)
    if path.exists() and not spec.force:
        rec = load_record(path)
        return {**rec, "_reused": True, "_path": str(path)}
    times = {"demos": 0.0, "render": 0.0, "embed": 0.0, "states": 0.0, "fit": 0.0}
    t0 = time.perf_counter()
    demos = ensure_demos(spec.suite, spec.task, spec.protocol.demos, progress=spec.progress,
                         noise=DemoNoise.from_protocol(spec.protocol),
                         num_workers=spec.num_workers).first_steps(spec.protocol.demo_max_steps)
    times["demos"] = time.perf_counter() - t0
    cache = EmbeddingCache(progress=spec.progress)
    t0 = time.perf_counter()
    states = demo_state_observations(spec, demos, {"embed": 0.0})
    times["states"] = time.perf_counter() - t0
    # the state oracle's "embedding" is the same observation: read once
    embeddings = states if spec.backbone.inputs == "state" else demo_embeddings(spec, demos, cache, times)
    for ep, emb in zip(demos.episodes, embeddings):
        require_finite(emb, f"probe: embeddings of {spec.suite.name}/{spec.task} demo seed {ep.seed} by "
                            f"{spec.backbone.name} (weights {spec.backbone.weights.source})")
    t0 = time.perf_counter()
    result = probe(embeddings, states, settings, seed=spec.seed)
    times["fit"] = time.perf_counter() - t0
    record = {
        "kind": "probe", "probe_schema": PROBE_SCHEMA,
        "cell": {k: cell[k] for k in ("suite", "task", "camera", "backbone", "protocol")},
        "benchmark_id": spec.bench_id + f"|probe=ridge-observation-v{PROBE_TARGET_VERSION}",
        "r2": round(result.r2, 6), "r2_ci95": [round(result.low, 6), round(result.high, 6)],
        "lambda": result.lam, "validation_r2": {k: round(v, 6) for k, v in result.validation.items()},
        "episodes": {"train": result.train_episodes, "test": result.test_episodes}, "frames": result.frames,
        "target": {"what": "the suite's observation at each demo state", "dims_kept": result.dims,
                   "dims": int(states[0].shape[1])},
        "settings": {**settings.__dict__, "lambdas": list(settings.lambdas)},
        "backbone": {"name": spec.backbone.name, "arch": spec.backbone.arch, "inputs": spec.backbone.inputs,
                     "weights_source": spec.backbone.weights.source, "weights_sha256": spec.backbone.weights.sha256,
                     "weights_notes": spec.backbone.weights.notes,
                     "preprocessing": spec.backbone.preprocessing.as_dict(), "precision": spec.backbone.precision},
        "render": spec.render.quality(),
        "demos": demos.summary(),
        "embedding_cache": cache.stats.__dict__,
        "seconds": {k: round(v, 2) for k, v in times.items()},
        "memory": {"peak_rss_mib": peak_rss_mib()},
        "versions": package_versions(spec.suite.versions()),
        "machine": machine_facts(),
        "git_sha": git_sha(),
        "config": spec.resolved_config,
    }
    atomic_write_json(path, record)
    return {**record, "_path": str(path)}


def probe_config(cfg: Any, explicit: list[str], echo: bool = True) -> list[dict[str, Any]]:
    """``evalkit probe`` on a composed config: one probe record per task and camera."""
    from evalkit.api import cell_spec, plan_run

    settings = probe_settings(cfg)
    plan = plan_run(cfg, list(explicit))
    if plan is None:
        return []
    out = []
    for camera in plan.cameras:
        for task in plan.tasks:
            rec = run_probe(cell_spec(cfg, list(explicit), plan, task, camera), settings)
            if echo:
                lo, hi = rec["r2_ci95"]
                print(f"{plan.suite.name}/{task} [{camera}] {plan.backbone.name}: probe R² {rec['r2']:.3f} "
                      f"(95% CI {lo:.3f} to {hi:.3f}; {rec['episodes']['test']} held-out episodes, "
                      f"lambda {rec['lambda']:g}) ({'reused' if rec.get('_reused') else 'new'} record "
                      f"{Path(rec['_path']).name})", flush=True)
            out.append(rec)
    return out
