# A grid over the entropy weights and seeds, trained as ONE vmapped program:
#   make sweep EXP=experiments/sweep-pointmass-alpha.yaml
base: pointmass-4goal.yaml
total_env_steps: 30000
grid:
  alpha2: [0.0, 0.01, 0.1]
  alpha3: [0.01, 0.05]
  seed: [0, 1]
