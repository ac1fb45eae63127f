"""UnVAIL teleop: a terminal UI with which a person flies the UAV (policy ``human``)."""
