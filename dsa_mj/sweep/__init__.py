"""Many runs of one experiment on dask.distributed: the spec, the runs, parquet results, the report."""

#: the spec file's keys, with an example: ``dsa-mj sweep --help`` prints it (dsa_mj/sweep/spec.py reads
#: them; declared here, where the command line's parser can read it without loading numpy)
SPEC_HELP = """\
SPEC is a TOML file; its keys (every one but experiment optional):

    experiment = "fast_positioning"   # a registered experiment
    smoke = false                     # the experiment's short smoke run (tests)
    seeds = [0, 1, 2]                 # or { start = 0, stop = 100 }: 0, 1, ..., 99
    design = "nominal"                # controllers designed from the nominal rig (model mismatch), or "rig"
    record = false                    # true: keep each task's run folder (recording, result.json; no figures)
    config = "base.toml"              # optional: the nominal rig (a --config file, relative to the spec)

    [grid]                            # every combination of these values, for every seed
    "fine.k_N_per_m" = [36.0, 48.0]                  # absolute values
    "coarse.K_ac_N_per_V" = { scale = [0.9, 1.1] }   # factors on the nominal value

    [random]                          # one draw per seed (the same for every grid point of that seed)
    "frame.m_kg" = { uniform = [5.0, 50.0] }         # absolute, uniform
    "fine.c_N_s_per_m" = { loguniform = [0.01, 0.1] }
    "fine.K_af_N_per_V" = { scale = [0.9, 1.1] }     # factor on the nominal value, uniform
    "friction.*_N" = { logscale = [0.5, 2.0] }       # one factor, log-uniform, on every matching key

Keys of [grid] and [random] are the rig's parameters as a --config file names them (GROUP.NAME:
fine.k_N_per_m, coarse.K_ac_N_per_V, frame.m_kg, ...; a pattern such as friction.*_N sets every
matching key by one factor). Every value is checked against the parameter's allowed range before
anything runs. Results go to --out (default runs/sweeps/SPEC_STEM): results.parquet (one row per
task), report.md / report.json (per grid cell: the figures' median and range, the claims met),
figures/*.png; a rerun of the same command runs only the tasks not stored yet."""
