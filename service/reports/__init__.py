"""Health reports (JSON, HTML, PDF) and their figures."""
