"""The experiment: `arms` (arms as data, their groups and pairs, the paper's experiment and its
claims) and `statistics` (of arms over seeds). Import the modules: this face loads none of them
(scipy and matplotlib cost seconds of import)."""
