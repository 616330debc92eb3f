# One image for every gridmpc process of docker-compose.yml: plant, wams, recorder and the area
# controllers differ only in the subcommand (the compose `command:`), e.g. `gridmpc area --area A1`.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg

WORKDIR /app

# The dependencies first, read from pyproject.toml (with the `fast` extra: numba for the plant's
# compiled step): this layer is rebuilt only when it changes.
COPY pyproject.toml ./
RUN python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; print('\n'.join(p['dependencies'] + p['optional-dependencies']['fast']))" \
        > /tmp/requirements.txt \
 && pip install -r /tmp/requirements.txt

# The project as a working tree in /app, installed editable: the code finds scenarios/ (plant/scenario.py
# SCENARIOS_DIR = <package>/../scenarios) and area_controller/configs/ next to its packages.
COPY . .
# (building a Simulator compiles the plant's step kernel into plant/__pycache__, so that the plant
# container starts without compiling)
RUN pip install --no-deps -e . \
 && python -c "from plant.scenario import load_scenario; from area_controller.areas import resolve_config_path; load_scenario('fault-bus1'); resolve_config_path('paper70-2areas')" \
 && python -c "from plant.case import load_case; from plant.system import PowerSystem; from plant.simulator import Simulator; assert Simulator(PowerSystem(load_case('paper70'))).kernel is not None" \
 && gridmpc --help > /dev/null

ENTRYPOINT ["gridmpc"]
CMD ["--help"]
