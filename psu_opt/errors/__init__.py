"""Geometric source errors: the catalog and the exact erroneous chain (the virtual prototype)."""

from psu_opt.errors.catalog import Catalog, ErrorEntry, build_catalog, catalog_names

__all__ = ["Catalog", "ErrorEntry", "build_catalog", "catalog_names"]
