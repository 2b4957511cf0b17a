# ihVS-NVAE hyperparameters (DESIGN.md section 2). Lengths are millimetres inside the model;
# the inference API converts to metres. Saved, resolved, inside every checkpoint.
name: ihvs
z_dim: 4                      # in-hand latent; the pose in the hand has one free axis, some room to spare
dt_s: 0.5                     # the 2 Hz control period of data collection
transition_velocity: step_mean  # u_t = mean over the step of the commanded speedL profile (the ramp
                              # at 0.25 m/s^2 makes a step up to 0.6 mm shorter than dt * sent velocity)
sigma_x_mm: 0.05              # transition noise: the UR3e repeats to 0.03 mm; the sim's steps follow
                              # dt * u_t to 0.024 mm rms
sigma_g_mm:                   # spread of the goal about the origin, per axis
  x: 1.0                      # the pick pose hardly varies across the row of slots
  y: null                     # null: the product's suction range as a uniform std, range / sqrt(3)
std_floor_mm: 0.01            # posterior std of x never below this: keeps the KL finite
z_std_floor: 0.01             # the same for z
image_std: 0.3                # pixel std of the Gaussian decoders (pixels 0..1); at 0.1 the reconstruction
                              # outweighs the transition prior and stretches the latent (cable: scale 1.15)
network:
  encoder_channels: [16, 32, 32, 32]   # stride-2 convs, 64 -> 4 px: small features keep x tied to position
  decoder_channels: [32, 32, 32, 16]
  hidden_units: 16            # the paper's MLP heads: two hidden layers of 16 units, LeakyReLU
  hidden_layers: 2
  leaky_slope: 0.01
  decoder_hidden_units: 128   # the decoders' MLP: wider, it has to draw the whole image
  head_scale_mm: 10.0         # position heads output mm per unit activation (conditioning)
training:
  learning_rate: 3.0e-4       # Adam, as in the paper
  final_lr_fraction: 0.1      # half-cosine decay to 3e-5 over the epochs: a steady last epoch
  epochs: 100
  batch_size: 32              # transitions per step (batch size 1 trains badly)
  goal_batch_size: 16         # (I_z, I_g) pairs per step
  kl_warmup_epochs: 10        # KL weight ramps 0.1 -> 1 over these epochs
  kl_warmup_start: 0.1
  holdout_fraction: 0.17      # episodes kept out of training: 10 of the paper's 60
  recentre_goals: true        # after each epoch, put the origin at the mean goal latent (an exact
                              # symmetry of L_x and L_z; Adam alone moves an offset ~0.003 mm a step)
  threads: 1                  # one thread per training: on a shared 2-core machine two threads that
                              # wait on each other run up to 10x slower than one
  seed: 0
