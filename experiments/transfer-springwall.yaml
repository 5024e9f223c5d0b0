# Transfer of the springwall family (make transfer TASK=springwall CKPT=<pretrain run> METHOD=ours|scratch|taskid|noinference):
# the same budget for every method; the controller redraws z every 50 steps.
z_period: 50
num_envs: 1024
batch_size: 256
seq_len: 4
history: 0
lr_policy: 1.0e-4
lr_q: 1.0e-4
alpha3: 1.0e-4
total_env_steps: 20000000
learning_starts: 5000
eval_every: 1000000
