# The paper's real UR5 task: 20 correct + 20 failed teleoperated demonstrations, 400 steps at 30 Hz.
# Your own recordings; import them with:
#   python scripts/import_episodes.py --src DIR --labels labels.csv --repo local/ur5_push_block \
#       --fps 30 --camera-map top=fixed,wrist=wrist --task "push the block to the cup"
repo_id: local/ur5_push_block
root: ur5_push_block            # relative roots live under $PROGRESSOR_DATA (default: <repo>/data)
source: user
camera: observation.images.fixed   # the paper feeds the fixed third-person camera to reward models
goal:
  episode: null            # null = the first episode with episode_success == 1
  frame: -1                # its final frame
task: "push the block to the cup"
success_criterion: "the block ends within 5 cm of the cup"
