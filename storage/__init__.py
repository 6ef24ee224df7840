"""The on-disk dataset (Zarr v3 / xarray). Every Zarr call of the project lives here."""
