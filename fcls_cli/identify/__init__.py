"""The four-step LuGre identification (thesis §3.1, spec identification.md)."""
