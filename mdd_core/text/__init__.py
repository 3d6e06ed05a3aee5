"""Text conditioning: hierarchical semantic aggregation (HSA) over a frozen local text encoder."""
