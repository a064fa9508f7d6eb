# The vanilla-ACT twin of rwr_act_paper.yaml: identical except omega = 0, which gives stock ACT's
# loss exactly (and still logs the weight statistics, all 1), so the two runs differ only in omega.
batch_size: 64
policy:
  type: rwr_act
  chunk_size: 30
  n_action_steps: 30
  temporal_ensemble_coeff: null
  optimizer_lr: 1.0e-5
  optimizer_lr_backbone: 1.0e-5
  omega: 0.0
  reward_key: reward.progressor
