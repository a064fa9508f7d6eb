# The vanilla-ACT twin of rwr_act_paper.yaml: identical except omega = 0, which gives stock ACT's
# loss exactly (and still logs the weight statistics, all 1), so the two runs differ only in omega.
# Like rwr_act_paper it reads the reward column (policy.reward_key) and refuses a dataset without one;
# for an unannotated dataset run stock ACT with the same values (--policy.type=act --policy.chunk_size=30
# --policy.n_action_steps=30 --policy.temporal_ensemble_coeff=null --policy.optimizer_lr=1e-5
# --policy.optimizer_lr_backbone=1e-5 --batch_size=64).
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
