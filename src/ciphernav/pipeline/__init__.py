"""The application layer: each use of a trained model, as the commands and benchmarks run it.

- `frames`: the calibration frames (training-side worlds) and the held-out frames (evaluation
  worlds or a data file's held-out split) a model is exported on and measured on;
- `export`: a model file -> its server layers -> a Program (`config.ExportConfig`) -> a
  compiled plan saved beside it;
- `intervals`: how often held-out activation inputs leave the Program's calibrated intervals;
- `evaluation`: a model run encrypted on held-out frames, with every figure `fhe-eval` writes,
  and the paper's Fourier-domain convolution of its first layer.

Callers (the CLI, `ciphernav.bench`, the benchmark scripts) pass settings in and get results
back; progress goes to a `log.Log` they give. Nothing here parses options or prints by itself,
and no error is a CLI error: a request that cannot be served raises `errors.PipelineError`.
"""
