"""Campaigns: every combination of controller x preset x seed x varied parameters, flown
offline on all cores or a Dask cluster (docs/campaigns.md)."""
