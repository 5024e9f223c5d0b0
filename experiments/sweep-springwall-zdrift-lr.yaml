# The first candidate to hold p(z|t) on springwall (docs/results.md §4s): a slower embedding rate.
# sweep-springwall-zdrift.yaml's settings (§4s's rewards and replay ratio, CPU-sized, 3,000 updates)
# with lr_embedding 0 (= lr_policy, 1e-4), 1e-5 and 1e-6, for ours (α2 = 1e-3) and noinference (α2 = 0);
# ONE vmapped program of 6 points:
#   make sweep EXP=experiments/sweep-springwall-zdrift-lr.yaml
# then: python experiments/repro/curves.py runs/<sweep>/points/{0..5} --keys embedding/entropy inference/log_q entropy/policy --steps 2400,4000,6000,8000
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
  lr_embedding: [0.0, 0.00001, 0.000001]
  alpha2: [0.001, 0.0]
