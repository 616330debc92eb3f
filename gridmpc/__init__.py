"""The gridmpc application: command-line interface, in-process closed-loop runner, process
launcher, recorder and reports. The numerical core lives in plant/, area_controller/, wams/ and
bus_schemas/; nothing here is needed to use them as a library."""
