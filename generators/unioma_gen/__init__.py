"""MuJoCo stand-ins of the paper's benchmarks, written in unioma's dataset format."""
