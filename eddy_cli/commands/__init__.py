"""The ``eddy-gym`` commands, one module per group; each holds its commands and their flags.

* :mod:`~eddy_cli.commands.physics`: ``info``, ``field``, ``islands``, ``export``
* :mod:`~eddy_cli.commands.evaluate`: ``evaluate``, ``reproduce``, ``benchmark``
* :mod:`~eddy_cli.commands.agents`: ``train``, ``sweep``, ``export-policy``
* :mod:`~eddy_cli.commands.hardware`: ``rollout``, ``emulate``, ``calibrate-camera``
* :mod:`~eddy_cli.commands.driver_check`: ``driver-check``
* :mod:`~eddy_cli.commands.replay`: ``replay``
* :mod:`~eddy_cli.commands.identify`: ``identify``

Each command is a :class:`~eddy_cli.common.Command`: its name, its help line and the function
that declares its flags; :mod:`eddy_cli.main` assembles them into the ``eddy-gym`` parser.
"""
