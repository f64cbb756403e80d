"""The water-bath plant: what the sphere and the coils do, without the sensing or the task.

- :mod:`~eddy_gym.plant.sample`: the sphere (radius, conductivity, weight, masses, drag law).
- :mod:`~eddy_gym.plant.actuators`: the coil drivers (lag, slew, coupling, saturation).
- :mod:`~eddy_gym.plant.dynamics`: the compiled equations of motion and their fixed-step integrator.
- :mod:`~eddy_gym.plant.randomization`: trial variation and domain randomization (seeded).
- :mod:`~eddy_gym.plant.rig`: the rig-realistic plant and its error sources.
- :mod:`~eddy_gym.plant.settings`: plant parameters fixed exactly (``--plant-set``, ``--plant-file``).
"""
