"""Learning control: laws, trajectories, safety, the iteration engine and the daemon.

Pure numerical code (``controller.laws``, trajectory maths, metrics, safety checks) works on numpy
arrays of shape (T, 7); the engine, store, telemetry and service do the I/O around it.
"""
