# The next springwall GPU run's setting in miniature (docs/results.md §4t): §4s's rewards (grasp term,
# place scale 0.3, α2 = 1e-3 for ours) with p(z|t)'s std capped at 1 (embedding_log_std_max 0) and two critics
# (q_critics 2), at the fixed α3 = 0.01; CPU-sized (16 envs, 3,000 updates, RR 160 as on the GPU).
# ONE vmapped program of 4 points (ours / noinference x 2 seeds):
#   make sweep EXP=experiments/sweep-springwall-next.yaml
# sweep-springwall-next-tuned.yaml is the same with SAC's tuned α3 (a static setting, so its own program).
# then: python experiments/repro/curves.py runs/<sweep>/points/{0,1,2,3} --keys embedding/entropy entropy/policy --steps 2400,4000,6000,8000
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
  alpha2: [0.001, 0.0]
  seed: [0, 1]
