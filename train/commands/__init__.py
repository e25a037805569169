"""The command modules of ``active-caster``: argument handling and one call into library code.

Each imports only the standard library and :mod:`train.args` at its top, and its library inside
its ``run`` function, so that building the parser (``--help``) stays instant.
"""

from train.commands import bench, calibrate, compare, demo, evaluate, record, train

COMMANDS = (calibrate, record, train, evaluate, compare, demo, bench)
"""The commands in the order ``active-caster --help`` lists them."""
