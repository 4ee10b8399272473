<annotation>
  <filename>h0001_MED.JPG</filename>
  <size><width>320</width><height>240</height><depth>3</depth></size>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>97</xmin><ymin>177</ymin><xmax>113</xmax><ymax>214</ymax></bndbox></object>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>94</xmin><ymin>174</ymin><xmax>104</xmax><ymax>192</ymax></bndbox></object>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>156</xmin><ymin>161</ymin><xmax>160</xmax><ymax>170</ymax></bndbox></object>
</annotation>
