"""Pure computation: sloshing models, motion profiles, shapers, optimal control and recipes."""
