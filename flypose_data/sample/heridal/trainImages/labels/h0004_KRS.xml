<annotation>
  <filename>h0004_KRS.JPG</filename>
  <size><width>320</width><height>240</height><depth>3</depth></size>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>169</xmin><ymin>176</ymin><xmax>174</xmax><ymax>188</ymax></bndbox></object>
</annotation>
