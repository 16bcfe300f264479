# The study's Figure 6 schedule (paper_auto) with a tenth of the episodes of each session, to
# fit a CPU: 50 x 1000 steps, then 500 x 100, then 100 x 500, alpha reset to alpha.init at the
# start of each session (150k env steps in all, plus prefill).
defaults:
  - /schema_schedule@_here_
  - _self_
name: paper_auto_small
sessions:
  - {episodes: 50, max_episode_steps: 1000, reset_alpha: true}
  - {episodes: 500, max_episode_steps: 100, reset_alpha: true}
  - {episodes: 100, max_episode_steps: 500, reset_alpha: true}
