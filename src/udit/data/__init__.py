"""Robomimic-style HDF5 demonstrations: read into training windows, and written by collection."""
