"""The documentation site's generated pages (mkdocs, see ``mkdocs.yml`` and ``docs/hooks.py``)."""
