# R3M FCNetwork (Franka Kitchen): BatchNorm1d(input) -> MLP (256, 256), tanh, no history.
# R3M's BatchNormMLP also scales `list(model.parameters())[-2:]` by 1e-2, but its FCNetwork registers
# the BatchNorm before the Linear layers, so there it hits the last Linear's weight and bias.
name: r3m
hidden: [256, 256]
activation: tanh
history: 1
fusion: none
batchnorm: true
init_scale: 0.01
init_scale_target: last_linear
dropout: 0.0
