"""The ToBo paper's published numbers, one CSV per table (package data; see evalkit.report)."""
