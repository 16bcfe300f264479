# The study's Figure 4 (fixed alpha = 1): 500 episodes of 1000 steps, then two sessions of
# 5000 episodes of 30 steps (800k env steps in all, plus prefill).
defaults:
  - /schema_schedule@_here_
  - _self_
name: paper_fixed
sessions:
  - {episodes: 500, max_episode_steps: 1000, reset_alpha: false}
  - {episodes: 5000, max_episode_steps: 30, reset_alpha: false}
  - {episodes: 5000, max_episode_steps: 30, reset_alpha: false}
