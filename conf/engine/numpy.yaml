# The CPU engine, the schema's default (lwh/schema.py, EngineSchema): numpy arrays, one core
# per process (lwh/engine).
