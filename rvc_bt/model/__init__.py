"""Robot and eye models: URDF text + trocar point → Pinocchio model with the controller's frames."""
