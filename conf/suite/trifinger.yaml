# TriFinger (CortexBench's trifinger_vc: reach_cube, move_cube) on trifinger_simulation. Suite
# facts live in evalkit/envs/trifinger.py; this file holds the suite's values for each protocol
# (they override conf/protocol/*.yaml).
name: trifinger
policy: trifinger      # MLP (2000, 2000) ReLU, no batch norm, the embedding fed straight in (rep_to_policy=none)
protocols:
  paper:               # trifinger_vc bc_default.yaml + task/reach_cube.yaml, as RSP's run_train.sh calls it
    demos: 100         # the 100 train demos; evaluation: 25 episodes (CortexBench: the 25 test demos)
    render_size: 270   # the TriFinger cameras' image size; vit_transforms: Resize(256, bicubic) + CenterCrop(224)
    interpolation: bicubic
    train:
      unit: epoch
      length: 100      # reach_cube: n_outer_iter 100, rollouts every 5 epochs ...
      eval_every: 5
      eval_offset: 0   # `(outer_i + 1) % 5 == 0`: after 5, 10, ..., 100 epochs
      eval_at_start: true  # ... and one before training, which counts in the maximum (bc_finetune.py)
      batch_size: 32
      optimizer: adamw
      lr: 1.0e-4
      weight_decay: 0.0
      sampling: shuffle
    eval:
      episodes: 25
      seed_mode: same
    tasks:             # task-specific values, merged over the section above
      move_cube:       # trifinger_vc task/move_cube.yaml: 1000 epochs, rollouts every 25
        train:
          length: 1000
          eval_every: 25
  quick:
    demos: 10
    train:
      unit: epoch
      length: 100
      eval_every: 50
      eval_offset: 0
      eval_at_start: true
      batch_size: 32
      optimizer: adamw
      lr: 1.0e-4
      weight_decay: 0.0
    eval:
      episodes: 5
      seed_mode: same
