"""Annotation tools that turn a few manual labels into many (paper 001 §V-A)."""

from __future__ import annotations
