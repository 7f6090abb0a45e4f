# `jepax show run=<dir>` | `jepax show corpus=<dir>`; schema jepax.show.ShowConfig.
defaults:
  - show_schema
  - _self_
