"""Leaves every layer may use: bounded parsing of outside data, the package's data files."""
