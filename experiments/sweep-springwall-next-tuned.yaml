# sweep-springwall-next.yaml (docs/results.md §4t) with SAC's tuned α3 in place of the fixed 0.01: lr_alpha3 1e-3
# from α3 = 0.01 toward H[π] = 0.4 x 9 = 3.6 nats (§4d, §4m). lr_alpha3 is static, so this is its own program
# of 4 points (ours / noinference x 2 seeds):
#   make sweep EXP=experiments/sweep-springwall-next-tuned.yaml
# then: python experiments/repro/curves.py runs/<sweep>/points/{0,1,2,3} --keys embedding/entropy entropy/policy --steps 2400,4000,6000,8000
base: springwall.yaml
place_scale: 0.3
grasp_bonus: 0.25
embedding_log_std_max: 0.0
q_critics: 2
lr_alpha3: 0.001
target_entropy: 0.4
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
