"""Predicting a new flight: route + start state + destination forecast → trajectory with its spread."""
