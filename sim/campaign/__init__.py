"""Campaigns: many closed-loop runs on Dask distributed and their statistics (``emmae campaign``)."""
from .engine import (Campaign, CampaignOutcome, Run, builtin_campaigns, campaign_from_dict, connect, load_campaign,
                     run_batch, run_campaign)
from .summary import describe, order_stat, read_results, statistics, write_summary

__all__ = [n for n in dir() if not n.startswith("_")]
