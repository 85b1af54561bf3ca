"""The server-rendered dashboard: pages, their charts, sign-in sessions and the CSRF/Origin guard."""
