"""The C firmware kit (docs/firmware.md); ``firmware.ckit`` builds it for this host and binds it."""
