# Does holding z for the whole episode make z change what the arm does? (docs/results.md §4w.) §4v's
# miniature (§4u's GPU setting, CPU-sized: 16 envs, 3,000 updates, RR 160) with z drawn once an episode
# (z_period 0) instead of springwall.yaml's every 50 of the 200 steps (paper Fig. 3), at α2 = 1e-3
# (§4u's ours) and 1e-2; §4v's rows at the same α2 are the z_period 50 side. ONE vmapped program of 2 points:
#   make sweep EXP=experiments/sweep-springwall-zhold.yaml
# then: python experiments/repro/curves.py runs/<sweep>/points/{0,1} --keys inference/log_q entropy/policy --steps 4000,8000
#       python experiments/repro/zread.py runs/<sweep>/points/{0,1}
base: springwall.yaml
z_period: 0
place_scale: 0.3
grasp_bonus: 0.25
embedding_log_std_max: 0.0
q_critics: 2
num_envs: 16
batch_size: 32
updates_per_iter: 8
learning_starts: 2000
total_env_steps: 8000
chunk_iters: 25
eval_every: 0
grid:
  alpha2: [0.001, 0.01]
  seed: [0]
