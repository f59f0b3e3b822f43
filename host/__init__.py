"""The bench: plant physics (motor, inverter, brake, encoder, sensors)."""
