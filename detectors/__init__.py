"""Raw sensor data to VD features: the YOLO-style UAV detector and the CSM-radar noise model."""
