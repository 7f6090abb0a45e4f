# stable-worldmodel 0.1.1's CEMSolver, step for step: candidates searched unclipped, the final
# refit mean returned (the control loop clips what it executes). Budget: conf/search/<preset>.
defaults:
  - schema
  - _self_
name: cem
search:
  select: mean
  clip: false
