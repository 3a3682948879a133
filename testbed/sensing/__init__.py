"""Simulated sensors: camera, gimbal, image rendering, radar, LRF, GNSS, beacons, radio and RSSI
ranging."""
