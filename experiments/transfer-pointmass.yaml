# Transfer of TASK=pointmass: visit the left goal, then the right one (sparse).
# The controller redraws z every z_period=10 steps (10 decisions per 100-step episode).
total_env_steps: 30000
z_period: 10
num_envs: 16
batch_size: 32
seq_len: 5
history: 0
chunk_iters: 50
learning_starts: 500
lr_policy: 3.0e-4
lr_q: 1.0e-3
tau: 0.02
alpha3: 0.05
eval_every: 5000
