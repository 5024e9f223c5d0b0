# A cap on p(z|t)'s std on springwall (docs/results.md §4s): embedding_log_std_max 0 (std ≤ 1, where 2 is the shared bound).
# sweep-springwall-zdrift.yaml's settings (CPU-sized, 3,000 updates) with embedding_log_std_max: 0, for ours
# (α2 = 1e-3) and noinference (α2 = 0); ONE vmapped program of 2 points:
#   make sweep EXP=experiments/sweep-springwall-zdrift-cap.yaml
# then: python experiments/repro/curves.py runs/<sweep>/points/{0,1} --keys embedding/entropy inference/log_q entropy/policy --steps 2400,4000,6000,8000
base: springwall.yaml
place_scale: 0.3
grasp_bonus: 0.25
embedding_log_std_max: 0.0
num_envs: 16
batch_size: 32
updates_per_iter: 8
learning_starts: 2000
total_env_steps: 8000
chunk_iters: 25
eval_every: 0
grid:
  alpha2: [0.001, 0.0]
