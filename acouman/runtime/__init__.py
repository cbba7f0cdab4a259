"""The rig runtime: the 25 Hz loop, the generator bus, the trigger, position sensing, logs,
safety and the simulated rig."""
