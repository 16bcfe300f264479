# The study's Figure 4 schedule (paper_fixed) with a tenth of the episodes of each session, to
# fit a CPU: 50 episodes of 1000 steps, then two sessions of 500 episodes of 30 steps (80k env
# steps in all, plus prefill; alpha is never reset, as in the study's fixed-alpha runs).
defaults:
  - /schema_schedule@_here_
  - _self_
name: paper_fixed_small
sessions:
  - {episodes: 50, max_episode_steps: 1000, reset_alpha: false}
  - {episodes: 500, max_episode_steps: 30, reset_alpha: false}
  - {episodes: 500, max_episode_steps: 30, reset_alpha: false}
