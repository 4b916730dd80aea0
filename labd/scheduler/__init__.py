"""The trial scheduler: runs queued recipes back to back, each one recorded end to end."""
