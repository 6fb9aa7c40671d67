"""Learned-model input features computed from depth: the depth-normal grid of paper 003."""
