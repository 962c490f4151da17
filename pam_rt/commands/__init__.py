"""Subcommands of ``pam-rt``; one module each, registered by :mod:`pam_rt.cli`."""
