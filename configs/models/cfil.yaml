# The CFIL + in-hand-view CNN baseline (DESIGN.md section 5): two CNN regressors trained from the
# same collected data as ihVS-NVAE. The same convolutional stack as the ihVS-NVAE encoders, so the
# comparison is between the methods, not the feature extractors. Lengths in millimetres.
name: cfil
approach: one_shot            # one straight move by CNN 1's offset estimated at the start, as the
                              # baseline is described; "servo": the 2 Hz loop on CNN 1's estimate
network:
  encoder_channels: [16, 32, 32, 32]   # stride-2 convs, 64 -> 4 px, as ihVS-NVAE's encoders
  hidden_units: 64            # a regressor's MLP head: two hidden layers, LeakyReLU
  hidden_layers: 2
  leaky_slope: 0.01
  head_scale_mm: 10.0         # outputs mm per unit activation (conditioning)
training:
  learning_rate: 1.0e-3       # Adam; plain regression tolerates more than the VAE's 3e-4
  epochs: 60
  batch_size: 32
  holdout_fraction: 0.17      # the same episodes held out as ihVS-NVAE's (same fraction and seed)
  threads: 2
  seed: 0
