"""The corpus format, below the environments: shards and manifest (:mod:`jepax.data.corpus`),
the collection plan (:mod:`jepax.data.plan`), the window batch layout (:mod:`jepax.data.batch`),
the window datasets (:mod:`jepax.data.windows`, :mod:`jepax.data.segments`) and the experts'
noise model (:mod:`jepax.data.noise`). What writes a corpus lives in :mod:`jepax.collect`.
"""
