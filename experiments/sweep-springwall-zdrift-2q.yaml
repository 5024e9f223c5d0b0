# A second candidate to hold p(z|t) on springwall (docs/results.md §4s): two critics (clipped double-Q).
# sweep-springwall-zdrift.yaml's settings (CPU-sized, 3,000 updates) with q_critics: 2, for ours
# (α2 = 1e-3) and noinference (α2 = 0); ONE vmapped program of 2 points:
#   make sweep EXP=experiments/sweep-springwall-zdrift-2q.yaml
# then: python experiments/repro/curves.py runs/<sweep>/points/{0,1} --keys embedding/entropy inference/log_q entropy/policy --steps 2400,4000,6000,8000
base: springwall.yaml
place_scale: 0.3
grasp_bonus: 0.25
q_critics: 2
num_envs: 16
batch_size: 32
updates_per_iter: 8
learning_starts: 2000
total_env_steps: 8000
chunk_iters: 25
eval_every: 0
grid:
  alpha2: [0.001, 0.0]
