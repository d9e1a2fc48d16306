"""Localization rounds: the plan, the engine that runs one (discovery, configuration, each sensor active in turn), its tally, and discovery."""
