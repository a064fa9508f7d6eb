# The paper's real UR5 task: 20 correct + 20 failed teleoperated demonstrations, 400 steps at 30 Hz.
# Your own recordings; import them with:
#   python scripts/import_episodes.py --src DIR --labels labels.csv --repo local/ur5_drawer_close \
#       --fps 30 --camera-map top=fixed,wrist=wrist --task "close the drawer"
repo_id: local/ur5_drawer_close
root: ur5_drawer_close            # relative roots live under $PROGRESSOR_DATA (default: <repo>/data)
source: user
camera: observation.images.fixed   # the paper feeds the fixed third-person camera to reward models
goal:
  episode: null            # null = the first episode with episode_success == 1
  frame: -1                # its final frame
task: "close the drawer"
success_criterion: "the drawer is within 1 cm of fully closed"
