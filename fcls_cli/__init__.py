"""fcls: friction compensation analysis for the Fokker Control Loading System stick."""

__version__ = "0.1.0"
