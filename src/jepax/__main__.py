"""`python -m jepax ...`: the `jepax` command without its console script (a source checkout on
``PYTHONPATH``, say)."""

from jepax.cli import main

main()
