"""Who may call: API keys and the gate that checks them before a request is read."""
