# Paper §6.2, Table 1: pretrain the lwall family's two skills (task lwall-pretrain, T = 2) — METHOD=ours.
# z is redrawn every 50 steps (paper Fig. 3). Table 1's minibatch is per worker (16 workers);
# we use one batch of 256 sequences on the GPU.
task: lwall-pretrain
embedding: gaussian
latent_dim: 3
z_period: 50
num_envs: 1024
batch_size: 256
seq_len: 10
replay_capacity: 100000
gamma: 0.99
alpha1: 1.0e-4
alpha2: 1.0e-5  # Table 1; beside α3 = 0.01 its term is ≥ 400x below the entropy term on springwall, ours ≈ noinference (docs/results.md §4l): alpha2=0.001 keeps Table 1's α2/α3
alpha3: 0.01  # Table 1: 1e-4, at which π's std collapsed on springwall (docs/results.md §4b–c; README "Arm α3")
lr_policy: 1.0e-4
lr_q: 1.0e-4
lr_inference: 1.0e-4
total_env_steps: 20000000
learning_starts: 20000
eval_every: 1000000
checkpoint_every: 2000000
