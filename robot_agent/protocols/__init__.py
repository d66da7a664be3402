"""Byte-level codecs of the device protocols, shared by the drivers and the emulators.

Pure functions with no I/O: Dynamixel Protocol 2.0, rosserial, Xsens Xbus, OptiTrack NatNet.
"""
