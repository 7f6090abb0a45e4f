# jepax import-lewm src=<file.h5> env=<pusht|tworoom|cube|reacher> out=<corpus dir>:
# convert one of LeWM's released HDF5 datasets into a jepax corpus (jepax.collect.lewm_import).
defaults:
  - import_lewm_schema
  - _self_
