"""Recording model, .aedat4 I/O, live capture, replay and the simulated DAVIS346C."""
