"""The mission planner (a pure layer): search area, allocation, mission items, mapping plans.

* `area`: the search area from GeoJSON, in local ENU metres (`gcs.estimation.frames`).
* `allocation`: circles -> contiguous shares of equal flying cost -> Dubins tours.
* `mission_items`: a tour -> MISSION_ITEM_INT list within a stated deviation.
* `mapping_plan`: stand-off orbits, vehicle count, orbit starts by assignment.

No I/O, no clock: `gcs.cli_plan` is the shell that reads and writes files.
"""
