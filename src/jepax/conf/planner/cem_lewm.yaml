# stable-worldmodel 0.1.1's CEMSolver, step for step: candidates searched unclipped, the final
# refit mean returned and executed as it is, as in swm's World. Budget: conf/search/<preset>.
defaults:
  - schema
  - _self_
name: cem
search:
  select: mean
  clip: false
