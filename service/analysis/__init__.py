"""Analyses of records against the twin: the pipeline, what pages store of it, twin views, gear files."""
