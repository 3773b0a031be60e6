# One image for every service of a run (router, plant, reference, agents): see docker-compose.yml,
# written by `formation compose SCENARIO`; and for a sweep's dask scheduler and workers
# (docs/deployment.md). The build compiles the message path (gcc, Python's
# headers), which the builtin FMUs need at run time too.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*
# the dependencies and the build's requirements first: a layer that changes with pyproject.toml
COPY pyproject.toml /src/pyproject.toml
RUN python -c "import tomllib; p = tomllib.load(open('/src/pyproject.toml', 'rb')); \
o = p['project']['optional-dependencies']; \
print('\n'.join(p['build-system']['requires'] + p['project']['dependencies'] + o['cluster']))" > /tmp/req.txt \
    && pip install --no-cache-dir -r /tmp/req.txt && rm /tmp/req.txt
COPY . /src
RUN pip install --no-cache-dir --no-build-isolation /src && rm -rf /src \
    && FORMATION_FMU_CACHE=/opt/formation/fmus python -c \
       "from plant.fmu.builtin import builtin_fmu; [builtin_fmu(m) for m in ('kinematic', 'dynamic', 'single_integrator', 'kinematic-fmi3')]" \
    && chmod -R a+rX /opt/formation \
    && useradd --uid 1000 --create-home formation && mkdir /runs && chown formation:formation /runs
COPY docker/entrypoint /usr/local/bin/formation-entrypoint
ENV PYTHONUNBUFFERED=1 FORMATION_FMU_CACHE=/opt/formation/fmus MPLCONFIGDIR=/tmp/matplotlib
WORKDIR /runs
ENTRYPOINT ["formation-entrypoint"]
CMD ["formation", "--help"]
