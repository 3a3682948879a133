"""The simulated world: PyBullet, airframes, rotors, flight control, setpoints and trajectories."""
