"""Who may call and what they may reach: API keys and users of the identity provider (principals
holding roles on paths of the asset tree), the gate that checks keys before a request is read, and
the authorisation by path of every route."""
