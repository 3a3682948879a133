"""The YOLO-style UAV detector: model, label assignment, loss, training, inference, metrics."""
