# switches the segmentation stage off: the pipeline stops before it
name: none
