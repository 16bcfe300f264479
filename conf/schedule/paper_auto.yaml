# The study's Figure 6 (auto alpha): 500 x 1000 steps, then 5000 x 100, then 1000 x 500,
# alpha reset to alpha.init at the start of each session (1.5M env steps in all, plus prefill).
defaults:
  - /schema_schedule@_here_
  - _self_
name: paper_auto
sessions:
  - {episodes: 500, max_episode_steps: 1000, reset_alpha: true}
  - {episodes: 5000, max_episode_steps: 100, reset_alpha: true}
  - {episodes: 1000, max_episode_steps: 500, reset_alpha: true}
