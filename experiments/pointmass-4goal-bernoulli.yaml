# Paper §6.1, Fig. 2 left: the 4-goal task with a multivariate Bernoulli embedding (3 bits, Concrete τ = 0.5).
# Small default that learns on a laptop CPU in about a minute; the paper's Table 1
# values (α, lr 1e-4) are for the arm and learn far more slowly on this sparse task.
task: pointmass-4goal
embedding: bernoulli
total_env_steps: 50000
num_envs: 16
batch_size: 32
chunk_iters: 125
lr_policy: 1.0e-4  # steadier than 3e-4 across seeds (sweep-pointmass-4goal-lr.yaml)
lr_q: 1.0e-3
lr_inference: 1.0e-3
tau: 0.02
alpha1: 0.01
alpha2: 0.01
alpha3: 0.05
eval_every: 10000
