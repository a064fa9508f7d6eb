# The paper's real UR5 task: 20 correct + 20 failed teleoperated demonstrations, 400 steps at 30 Hz.
# Your own recordings; import them with:
#   python scripts/import_episodes.py --src DIR --labels labels.csv --repo local/ur5_pick_place_cup \
#       --fps 30 --camera-map top=fixed,wrist=wrist --task "pick up the cup and place it in the box"
repo_id: local/ur5_pick_place_cup
root: ur5_pick_place_cup            # relative roots live under $PROGRESSOR_DATA (default: <repo>/data)
source: user
camera: observation.images.fixed   # the paper feeds the fixed third-person camera to reward models
goal:
  episode: null            # null = the first episode with episode_success == 1
  frame: -1                # its final frame
task: "pick up the cup and place it in the box"
success_criterion: "the cup is inside the box"
