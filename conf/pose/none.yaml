# switches the pose stage off: the pipeline stops before it
name: none
