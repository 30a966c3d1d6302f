"""The simulated eye, robot and microscope: devices that talk to the executive only over Zenoh."""
