# Paper A.6, Fig. 5 left: left-right WITHOUT the inference regularisation (alpha2 = 0).
# inference regularisation (alpha2 > 0). Also the pretraining of TASK=pointmass.
task: pointmass-leftright
embedding: gaussian
total_env_steps: 50000
num_envs: 16
batch_size: 32
chunk_iters: 125
lr_policy: 3.0e-4
lr_q: 1.0e-3
lr_inference: 1.0e-3
tau: 0.02
alpha1: 0.01
alpha2: 0.0
alpha3: 0.05
eval_every: 10000
