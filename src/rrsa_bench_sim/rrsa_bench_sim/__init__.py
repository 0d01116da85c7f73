"""Simulated hydraulic bench, RRSA electric model and power monitor of the RRSA HIL bench."""
