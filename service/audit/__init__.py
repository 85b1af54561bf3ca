"""The audit trail: who changed what, when and from where (service/audit/trail.py)."""
