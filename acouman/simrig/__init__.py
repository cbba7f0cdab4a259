"""The simulated rig: plants that feel the field the sent phases make, contact and adhesion,
cameras with delay and noise, rendered frames, and the simulated edges of the loop."""
