"""The experiment: `arms` (arms as data, their groups and pairs, the paper's experiment and its
claims), `pipeline` (train or reuse, evaluate or reuse, one report per setting, generalisation),
`merge` (the reports of several calls as one), `statistics` (of arms over seeds), `plan` (a
whole experiment as GPU jobs), `report` and `figures` (what a comparison writes). Import the
modules: this face loads none of them (scipy and matplotlib cost seconds of import)."""
