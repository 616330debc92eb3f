"""The area controllers: area configurations, dynamic equivalents, models, MPC schemes, estimators.

What the names stand for (one thing each):
  Area            one area of a configuration: its generators, buses, inputs, ties and PMUs
  AreaSet         the areas of one configuration file (``configs/*.toml``) over one case
  ReducedCase     an area's own case: its buses and machines, the rest of the grid as coherent-group
                  equivalents (:mod:`area_controller.equivalent`)
  AreaModel       the linear model an area's MPC predicts with (:mod:`area_controller.area_model`)
  AreaDSE         an area's dynamic state estimator from its own PMUs (:mod:`area_controller.dse`)
  ControllerBundle  one controller (of an area, or the central one) with its model, estimator and MPC
Elsewhere: ``bus_schemas.AreaState`` (the state snapshot of an area on the bus),
``gridmpc.driver.ControllerPort`` (what the plant knows of one controller) and
``gridmpc.runtime.area_proc.ControllerProcess`` (a controller's process).
"""
