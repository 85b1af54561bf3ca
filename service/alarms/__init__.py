"""Alarm rules, their evaluation and the alarm store."""
