# What drives p(z|t)'s std to its bound on springwall (docs/results.md §4s)? α1 (the embedding's
# entropy weight), α2 (ours 1e-3 / noinference 0) and α3 (π's entropy weight) each on and off, at §4s's settings
# (place term 0.3 m, grasp term) and replay ratio (8 updates an iteration, 32 x 10 over 16 envs:
# RR 160), for 3,000 updates; ONE vmapped program of 8 points, CPU-sized (128 envs in all):
#   make sweep EXP=experiments/sweep-springwall-zdrift.yaml
# then: python experiments/repro/curves.py runs/<sweep>/points/{0..7} --keys embedding/entropy inference/log_q entropy/policy --steps 2400,4000,6000,8000
base: springwall.yaml
place_scale: 0.3
grasp_bonus: 0.25
num_envs: 16
batch_size: 32
updates_per_iter: 8
learning_starts: 2000
total_env_steps: 8000
chunk_iters: 25
eval_every: 0
grid:
  alpha1: [0.0001, 0.0]
  alpha2: [0.001, 0.0]
  alpha3: [0.01, 0.0]
