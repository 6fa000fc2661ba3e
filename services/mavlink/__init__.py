"""MAVLink 2: the aircraft as a MAVLink vehicle (gateway.py) and the ground station flying one (ground.py)."""
