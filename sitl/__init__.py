"""Simulated BlueROV2 running ArduSub: truth dynamics and a MAVLink autopilot emulation."""
