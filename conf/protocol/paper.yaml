# The original evaluation code's settings. Generic defaults below follow CortexBench's
# MuJoCo suites (eai-vc cortexbench/mujoco_vc/visual_imitation, train_loop.py and mjrl);
# each suite's `protocols["paper"]` (in its class; `suite.protocols.paper` here) holds its own values (demos,
# episodes, ...), which take precedence. docs/protocols.md compares every value with the
# original code, line by line.
name: paper
description: settings of the original evaluation code
demos: 25
render_size: 256          # render 256x256, then Resize(256) + CenterCrop(224)
crop_pct: 0.875           # backbone resize = input_size / crop_pct (256 for 224), then centre crop
precision: fp32
interpolation: null       # the backbone's own resize interpolation
demo_noise: 0.0           # execution noise of the expert while demos are recorded (DART); 0: noise-free
demo_noise_corr: 0.0      # lag-1 autocorrelation of that noise (AR(1) per action entry); 0: independent
demo_max_steps: null      # train on at most this many steps of each demo; null: whole demos
# `seeds=protocol` sweeps these: the run seeds of RSP's CortexBench scripts (the ToBo paper's
# protocol). Evaluation episodes are seed + j, so no two of these share an episode.
seeds: [12345, 23451, 34512, 45123, 51234]
train:
  unit: epoch
  length: 100             # 100 epochs over the demos
  batch_size: 256
  optimizer: adam
  lr: 1.0e-3
  weight_decay: 0.0
  sampling: shuffle       # DataLoader(shuffle=True), no drop_last
  eval_every: 5           # train_loop.py: `epoch % 5 == 0 and epoch > 0` on the 0-based epoch just trained,
  eval_offset: 1          # i.e. after 6, 11, ..., 96 epochs ...
  eval_at_start: false
  eval_at_end: true       # ... and after the last (`epoch == epochs - 1`): 20 evaluations
eval:
  episodes: 25
  seed_mode: same         # every evaluation: sample_paths(base_seed=seed), episode j seeded seed + j
  stop_on_done: true      # mjrl's sampler ends a path when the env says done (Adroit pen: the pen dropped)
  max_steps: null         # the task's horizon (a number cuts every episode short: smoke checks, tests)
