# evalkit's top-level configuration. Every key can be overridden on the command line:
#   python -m evalkit run backbone=random_vit_s16 suite=metaworld task=drawer-open protocol=quick
defaults:
  - backbone: random_vit_s16
  - suite: metaworld
  - policy: auto          # auto: the suite names its policy
  - protocol: paper
  - launcher: basic       # basic (in-process) | joblib (process pool) | slurm | submitit_local | ray
  - _self_
  - override hydra/job_logging: stdout

command: run          # run | demos | probe (set by `python -m evalkit <command>`)
task: null            # null: every task of the suite
camera: null          # null: the suite's default camera
seed: 0
seeds: null           # protocol: sweep the protocol's own seed list (run -m is implied)
n: null               # demos only: episodes to record (null: the protocol's demo count)
force: false          # run again even if the cell's record exists
results_dir: ./results
device: cpu           # torch device for the backbone and the policy
num_envs: null        # environments stepped together in rollouts (null: all episodes at once)
num_workers: null     # processes that record demos and step/render rollouts (null: one per core; 0: in this process)
cache_frames: true    # keep re-rendered demo frames on disk under EVALKIT_HOME (large)
demos_path: null      # a folder of demos recorded elsewhere (franka_kitchen: R3M's <camera>/<task>.pickle); null: the expert's
render:
  width: null         # null: the protocol's render size
  height: null
  shadows: false
  reflections: false
  offsamples: 0
  backend: egl        # egl | osmesa | glfw; selected before MuJoCo is imported

hydra:
  job:
    chdir: false
  output_subdir: null
  run:
    dir: .
  sweep:
    dir: ${results_dir}/multirun
    subdir: ${hydra.job.num}
progress: null        # progress bars: null = when stderr is a terminal
loggers:
  tensorboard: false  # TensorBoard scalars per run under <results_dir>/tensorboard/<cell id>
  wandb: false        # false | offline (no account needed) | online
  wandb_project: evalkit
probe:                # probe only: ridge from embeddings to the suite's observation at each demo frame
  holdout: 0.2        # the last demo episodes (by seed) held out for the R2
  val: 0.25           # of the others, the last ones that pick the regulariser
  lambdas: [1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0]
  bootstrap: 1000     # resamples of the held-out episodes for the 95% interval
video:
  enabled: false      # mp4 of rollouts of the best and the final evaluation under <results_dir>/videos
  episodes: 1         # episodes filmed per evaluation
  fps: 20
