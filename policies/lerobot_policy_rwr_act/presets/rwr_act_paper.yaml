# PROGRESSOR's RWR-ACT hyperparameters. Use with
#   lerobot-train --config_path=<this file> --dataset.repo_id=... --dataset.root=... [--key=value ...]
# or `lerobot train preset=rwr_act_paper dataset.repo_id=... dataset.root=...`.
# Command-line flags override anything set here.
batch_size: 64
policy:
  type: rwr_act
  chunk_size: 30
  n_action_steps: 30
  temporal_ensemble_coeff: null
  optimizer_lr: 1.0e-5
  optimizer_lr_backbone: 1.0e-5
  omega: 0.1
  reward_key: reward.progressor
