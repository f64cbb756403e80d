"""The ``eddy-gym`` command line; the only package that imports all the others.

* :mod:`eddy_cli.main`: the parser assembly and :func:`main`, the console script;
* :mod:`eddy_cli.commands`: the commands, one module per group, each with its flags;
* :mod:`eddy_cli.common`: what the commands share (argument types, errors, output, signals);
* the runs behind the commands: :mod:`eddy_cli.evaluation_run` (one condition, as ``evaluate``
  runs it), :mod:`eddy_cli.benchmark`, :mod:`eddy_cli.reproduce`, :mod:`eddy_cli.policies`
  (policy names and model files to policies), :mod:`eddy_cli.policy_spec` and
  :mod:`eddy_cli.plant_options` (the plant flags of several commands).
"""

from eddy_cli.main import main

__all__ = ["main"]
