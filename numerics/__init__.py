"""Compiled numerics shared by the packages that must round as numpy does."""
