# Reference row: replay the source episode's recorded expert actions from the segment start.
defaults:
  - schema
  - _self_
name: expert
