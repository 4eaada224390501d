# DeepMind Control (CortexBench's five DMC tasks, dm_control's suite). Suite facts live in
# evalkit/envs/dmc.py: camera id 0 (`camera0`), action repeat 1 (dmc2gym frame_skip), 1000
# steps per episode, no proprioception, score = return / 10 (normalised by 1000, in %).
# This file holds the suite's values for each protocol (they override conf/protocol/*.yaml).
name: dmc
policy: cortexbench     # BatchNorm1d + MLP (256, 256, 256) ReLU, 3-frame flare history
protocols:
  paper:                # eai-vc DMC_BC_config.yaml: 100 demos, 100 epochs, eval every 5 with 10 episodes
    demos: 100
    # seeds: conf/protocol/paper.yaml's five, RSP's DMC script's run seeds
    eval:
      episodes: 10
  quick:                # CPU minutes: 3 demos and 3 episodes of 1000 steps, 10 epochs (evaluations at 6 and 10)
    demos: 3
    train:
      length: 10
      eval_every: 5
    eval:
      episodes: 3
