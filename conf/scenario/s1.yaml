# Scenario 1 (paper Tables 2-3): three random-waypoint beacons in a 20 x 20 km square centred
# on the origin, 0.050 km/s; 500 s. Its values are the schema's defaults, declared once with
# their units and rules in aoa_ipp/simulate.py (ScenarioParams), aoa_ipp/model.py
# (ModelParams) and aoa_ipp/beacons.py (RandomWaypointBeacons); docs/MODEL.md §Scenarios.
name: s1
