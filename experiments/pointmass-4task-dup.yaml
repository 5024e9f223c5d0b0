# Paper §6.1, Fig. 2 right: T = 4 with tasks 1 and 3 identical (goals up, right, up, left).
# The embedding should learn KL(p(z|t1) || p(z|t3)) ≈ 0 while the KL to tasks 2 and 4 stays large
# (metrics.jsonl: embedding/kl, plotted by `make plot`).
task: pointmass-4task-dup
embedding: gaussian
total_env_steps: 100000
num_envs: 16
batch_size: 32
chunk_iters: 125
lr_policy: 3.0e-4
lr_q: 1.0e-3
lr_inference: 1.0e-3
tau: 0.02
alpha1: 0.01
alpha2: 0.01
alpha3: 0.05
eval_every: 20000
