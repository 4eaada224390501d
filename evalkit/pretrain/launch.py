"""``evalkit pretrain ... launcher=slurm|submitit_local``: one pretraining job through submitit.

``run`` sweeps go to Slurm through hydra-submitit-launcher (``conf/launcher/slurm.yaml``);
``pretrain`` is one long job, not a sweep, so it hands itself to submitit directly, with the
same ``launcher.*`` keys and defaults as ``run``'s Slurm launcher (read from that file) plus
``launcher.nodes``:

- The job has ``nodes`` x ``gpus`` tasks, one DistributedDataParallel rank per GPU
  (``--ntasks-per-node=gpus --gpus-per-node=gpus``). Each task exports the ``torchrun``
  variables (``MASTER_ADDR``, ``MASTER_PORT``, ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``) from
  Slurm's through :class:`submitit.helpers.TorchDistributedEnvironment`, and then runs exactly
  what ``python -m evalkit pretrain`` runs without a launcher.
- Preempted or out of time, the job is requeued (submitit's ``checkpoint`` hook) and resumes
  from ``<out>/checkpoint-last.pth`` (``pretrain.resume=auto``), so a 400-epoch recipe survives
  a cluster's time limit.
- submitit's job files and logs go under ``<out>/.submitit/<job id>/``.

``launcher=submitit_local`` runs the same job with submitit's local executor (the tasks as local
processes, pickled and logged exactly as on Slurm, gloo on CPU): the Slurm path without a cluster.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Optional

from evalkit.errors import EvalkitError, MissingExtraError, UnknownNameError, UsageError, ValueRangeError

LAUNCHERS = ("slurm", "submitit_local")


@dataclass
class LaunchArgs:
    """``launcher.*`` keys of ``pretrain`` (defaults from ``conf/launcher/<name>.yaml``, as ``run``'s)."""

    name: str = "slurm"
    nodes: int = 1
    gpus: int = 1
    cpus: int = 8
    time_min: int = 240
    mem_gb: Optional[int] = None
    partition: Optional[str] = None
    account: Optional[str] = None
    qos: Optional[str] = None
    constraint: Optional[str] = None
    setup: Optional[list[str]] = None
    torch_threads: Optional[int] = None
    tasks: Optional[int] = None  # tasks (ranks) per node; default: gpus, or 1 on a CPU-only job
    wait: Optional[bool] = None  # wait for the job's end (default: yes for submitit_local, no for slurm)

    @property
    def tasks_per_node(self) -> int:
        """Ranks per node: ``tasks``, else one per GPU, else 1 (a CPU-only job)."""
        return int(self.tasks or self.gpus or 1)


def split_launcher(args: list[str]) -> tuple[list[str], list[str] | None]:
    """The pretrain arguments without ``launcher=`` and ``launcher.*``, and those (None: no launcher)."""
    launch = [a for a in args if a.startswith("launcher=") or a.startswith("launcher.")]
    rest = [a for a in args if a not in launch]
    if launch and not any(a.startswith("launcher=") for a in launch):
        raise UsageError(f"{launch[0]} needs a launcher: add launcher=slurm (or launcher=submitit_local)")
    return rest, (launch or None)


def launch_args(launch: list[str]) -> LaunchArgs:
    """``launcher=<name> launcher.<key>=...`` over the defaults of ``conf/launcher/<name>.yaml``."""
    import yaml

    from evalkit.arguments import parse_key_values

    name = next(a.split("=", 1)[1] for a in launch if a.startswith("launcher="))
    if name not in LAUNCHERS:
        raise UnknownNameError("pretrain launcher", name, LAUNCHERS)
    shipped = yaml.safe_load(resources.files("evalkit.conf").joinpath("launcher", f"{name}.yaml").read_text())
    known = {k: v for k, v in shipped["launcher"].items() if k in LaunchArgs.__dataclass_fields__}
    given = [a[len("launcher."):] for a in launch if a.startswith("launcher.")]
    opts = parse_key_values(given, LaunchArgs, "pretrain launcher") if given else LaunchArgs()
    keys = {a.split("=", 1)[0] for a in given}
    merged = LaunchArgs(**{**known, **{k: getattr(opts, k) for k in keys}, "name": name})
    for key in ("nodes", "gpus", "cpus", "time_min"):
        low = 0 if key == "gpus" else 1
        if getattr(merged, key) is None or int(getattr(merged, key)) < low:
            raise ValueRangeError(f"launcher.{key}", getattr(merged, key), f"an integer >= {low}")
    if merged.name == "submitit_local" and merged.nodes != 1:
        raise UsageError(f"launcher.nodes={merged.nodes}: submitit_local runs on this machine (1 node)")
    return merged


def _absolute(args: list[str]) -> list[str]:
    """``out=`` and a folder ``data=`` made absolute: the job may start in another directory."""
    fixed = []
    for a in args:
        key, _, value = a.partition("=")
        if key in ("out", "data") and value and not value.startswith("suite:"):
            a = f"{key}={Path(value).expanduser().resolve()}"
        fixed.append(a)
    return fixed


class PretrainJob:
    """The submitted callable: set up ``torch.distributed``'s variables from the job's, then pretrain.

    Its :meth:`checkpoint` is submitit's preemption and timeout hook: the same job is requeued, and
    resumes from the last checkpoint under ``out=``.
    """

    def __init__(self, args: list[str], torch_threads: int | None = None):
        self.args = list(args)
        self.torch_threads = torch_threads

    def __call__(self) -> str:
        import submitit

        env = submitit.JobEnvironment()
        if env.num_tasks > 1:
            submitit.helpers.TorchDistributedEnvironment().export(set_cuda_visible_devices=False, overwrite=True)
        if self.torch_threads:
            import torch

            torch.set_num_threads(int(self.torch_threads))
        from evalkit.pretrain.cli import main

        main(self.args)
        out = next(a.split("=", 1)[1] for a in self.args if a.startswith("out="))
        return str(Path(out) / "checkpoint-last.pth")

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        import submitit

        return submitit.helpers.DelayedSubmission(PretrainJob(self.args, self.torch_threads))


def executor(opts: LaunchArgs, folder: Path) -> Any:
    """The submitit executor of ``opts``: Slurm's, or the local one."""
    try:
        import submitit
    except ImportError as exc:
        raise MissingExtraError("submitit", "launchers", "pretrain launcher=" + opts.name) from exc
    tasks = opts.tasks_per_node
    if opts.name == "submitit_local":
        ex = submitit.LocalExecutor(folder=str(folder))
        ex.update_parameters(timeout_min=int(opts.time_min), tasks_per_node=tasks,
                             gpus_per_node=int(opts.gpus), cpus_per_task=int(opts.cpus))
        return ex
    try:
        ex = submitit.SlurmExecutor(folder=str(folder))
    except RuntimeError as exc:  # submitit found no srun
        raise UsageError("launcher=slurm needs a Slurm cluster (no srun here): submit from a login node, "
                         "or try the same job here with launcher=submitit_local") from exc
    ex.update_parameters(**slurm_parameters(opts))
    return ex


def slurm_parameters(opts: LaunchArgs) -> dict[str, Any]:
    """submitit's ``SlurmExecutor`` parameters of ``opts``: ``nodes`` x ``tasks`` ranks, a GPU each."""
    tasks = opts.tasks_per_node
    params = {"nodes": int(opts.nodes), "ntasks_per_node": tasks, "cpus_per_task": int(opts.cpus),
              "time": int(opts.time_min), "partition": opts.partition, "account": opts.account, "qos": opts.qos,
              "constraint": opts.constraint, "mem": f"{opts.mem_gb}GB" if opts.mem_gb else None,
              "setup": list(opts.setup or []), "job_name": "evalkit-pretrain"}
    if opts.gpus:
        params["gpus_per_node"] = int(opts.gpus)
    return {k: v for k, v in params.items() if v is not None}


def submit(rest: list[str], launch: list[str]) -> int:
    """Check the pretrain arguments here, then submit them as one job; print where it runs and logs."""
    from evalkit.pretrain.cli import build_config

    opts = launch_args(launch)
    args = _absolute(rest)
    cfg = build_config(args)  # every pretrain key is checked before anything is submitted
    tasks = opts.tasks_per_node
    if cfg.batch_size % (tasks * opts.nodes):
        raise UsageError(f"pretrain.batch_size={cfg.batch_size} is not divisible by the job's "
                         f"{tasks * opts.nodes} ranks ({opts.nodes} node(s) x {tasks} task(s))")
    folder = Path(cfg.out) / ".submitit" / "%j"
    job = executor(opts, folder).submit(PretrainJob(args, opts.torch_threads))
    print(f"pretrain: submitted {opts.name} job {job.job_id} ({opts.nodes} node(s) x {tasks} rank(s)); "
          f"logs {str(folder).replace('%j', str(job.job_id))}", flush=True)
    wait = opts.wait if opts.wait is not None else opts.name == "submitit_local"
    if not wait:
        print(f"pretrain: checkpoints will be written under {cfg.out}; a rerun of this command resumes there",
              flush=True)
        return 0
    from submitit.core.utils import FailedJobError

    try:
        result = job.results()[0]  # one result per task; rank 0's is the checkpoint
    except FailedJobError as exc:
        last = [line for line in str(exc).splitlines() if line.strip()]
        why = next((line.strip() for line in reversed(last) if "Error" in line and "FailedJobError" not in line),
                   "see its logs")
        raise EvalkitError(f"pretrain job {job.job_id} failed ({why}); logs in "
                           f"{str(folder).replace('%j', str(job.job_id))}") from exc
    print(f"pretrain: job {job.job_id} done: {result}", flush=True)
    return 0

