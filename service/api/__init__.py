"""The REST API: its routers, their shared dependencies and the OpenAPI error answers."""
