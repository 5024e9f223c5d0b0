# Does a larger α2 make z change what the arm does? (docs/results.md §4v.) §4u's GPU setting in miniature
# (§4s's rewards: grasp term, place scale 0.3; p(z|t)'s std capped at 1, two critics, the fixed α3 = 0.01;
# CPU-sized as §4t: 16 envs, 3,000 updates, RR 160 as on the GPU) with α2, the inference term's weight, at
# 0 (noinference), Table 1's ratio to α3 (1e-3, §4u's ours), 10x and 100x that. ONE vmapped program of 4 points:
#   make sweep EXP=experiments/sweep-springwall-alpha2.yaml
# then: python experiments/repro/curves.py runs/<sweep>/points/{0,1,2,3} --keys inference/log_q entropy/policy --steps 4000,8000
#       python experiments/repro/zread.py runs/<sweep>/points/{0,1,2,3}
base: springwall.yaml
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
  alpha2: [0.0, 0.001, 0.01, 0.1]
  seed: [0]
