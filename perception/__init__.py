"""Perception: camera images to detections, classes and poses."""
