# CortexBench TriFinger (trifinger_vc DeterministicPolicy): MLP (2000, 2000), ReLU, no batch norm,
# no frame history, PyTorch's default initialisation. The embedding goes straight into the MLP, as
# RSP's TriFinger script runs it (`rep_to_policy=none`, the protocol of the ToBo paper's numbers);
# trifinger_vc's own default, `linear_layer`, would put a trainable Linear(D, 784) + ReLU in between.
# move_cube's goal-image embedding is appended to the input by the runner (TaskSpec.goal_image):
# input = [embedding ++ goal embedding ++ fingertip positions].
name: trifinger
hidden: [2000, 2000]
activation: relu
history: 1
fusion: none
batchnorm: false
init_scale: 1.0
init_scale_target: none
dropout: 0.0
