"""Experiments over data sets: ImageFolder loaders (datasets), the thesis's experiments (thesis), reports."""
