"""Vehicles: telemetry conversion between real (or fake) vehicles and the mission, and fake-vehicle physics."""
