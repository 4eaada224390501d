# CortexBench / mjrl BatchNormMLP (FCNetworkWithBatchNorm): BatchNorm1d(input) -> MLP, ReLU, 3-frame flare history.
# Initialisation as the original runs it: BatchNormMLP scales `list(model.parameters())[-2:]` by 1e-2,
# meaning the last layer; FCNetworkWithBatchNorm registers its input BatchNorm after the Linear layers,
# so those are the BatchNorm's weight and bias: gamma starts at 0.01, beta at 0, the last Linear at
# PyTorch's default. (init_scale_target=last_linear gives what the code meant; init_scale=1 neither.)
name: cortexbench
hidden: [256, 256, 256]
activation: relu
history: 3
fusion: flare
batchnorm: true
init_scale: 0.01
init_scale_target: input_batchnorm
dropout: 0.0
