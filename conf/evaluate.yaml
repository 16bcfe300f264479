# python -m sacpipe.evaluate checkpoint=PATH episodes=10 [video=true]
defaults:
  - _self_
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none
  - override hydra/help: evaluate   # --help: conf/hydra/help/evaluate.yaml

checkpoint: ???        # a checkpoint directory, a run's checkpoints/ folder, or a run directory
episodes: 10
seed: 12345
device: auto
video: false
video_path: null       # default: <checkpoint>/../../videos/eval.mp4 (or .gif)
video_format: mp4      # mp4 or gif
video_steps: null      # env steps recorded (null: the whole episode; a GIF for docs: e.g. 150)
video_width: 320
video_height: 240
video_camera: track     # MuJoCo camera by name (track: follows the agent where the model has one); null: the env's default
fps: 30

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
