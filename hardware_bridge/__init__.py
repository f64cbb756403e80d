"""Runs any policy on the real coil array and cameras (wire protocol, runner, safety, emulator).

Fills in with the hardware-bridge issue.
"""
