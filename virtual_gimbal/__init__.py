"""Emulator of the gimbal's three motor controllers and of its motion (see README.md)."""
