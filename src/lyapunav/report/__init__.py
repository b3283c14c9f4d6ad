"""A study folder rendered as ``report.html`` (Jinja2 templates, autoescaped) and ``report.md``."""
