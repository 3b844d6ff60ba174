# Where runs and caches go. UNIPAD_OUTPUT / UNIPAD_CACHE override the defaults.
output_dir: ${oc.env:UNIPAD_OUTPUT,outputs}
run_dir: ${hydra:runtime.output_dir}
cache_dir: ${oc.env:UNIPAD_CACHE,.cache/unipad}
