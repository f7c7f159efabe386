# switches the reconstruction stage off: the pipeline stops before it
name: none
