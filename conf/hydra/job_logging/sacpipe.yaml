# Python logging for a training command (Hydra's job_logging): sacpipe's own lines (the run folder,
# one line per evaluation, the closing line) to the terminal as "sacpipe: ..." and, with a time
# stamp, to the command's log file (main.log in the run folder; RUN/resumes/<time>/ for a resume),
# also with progress=false. Other libraries' warnings go to both; their INFO records are dropped.
version: 1
formatters:
  sacpipe:
    format: 'sacpipe: %(message)s'
  simple:
    format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: sacpipe
    stream: ext://sys.stderr
  others:
    class: logging.StreamHandler
    formatter: simple
    stream: ext://sys.stderr
  file:
    class: logging.FileHandler
    formatter: simple
    filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    delay: true   # no file until a line is logged: a refused command writes none
loggers:
  sacpipe:
    level: INFO
    handlers: [console, file]
    propagate: false
root:
  level: WARNING
  handlers: [others, file]
disable_existing_loggers: false
