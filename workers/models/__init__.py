"""Learned models of the MAIL pipeline: the forward dynamics model and its batched predictor."""
