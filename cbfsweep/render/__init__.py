"""Figures and the report: PNG, HTML and Markdown drawn from stored results
(docs/architecture.md)."""
