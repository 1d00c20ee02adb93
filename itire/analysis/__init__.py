"""Offline analysis: session reports (figures + HTML) and the paper reproduction benchmark."""
