"""The MAVLink edge: transport (link), ArduSub vehicle session, trajectory upload protocol."""
