<annotation>
  <filename>h0103_MED.JPG</filename>
  <size><width>320</width><height>240</height><depth>3</depth></size>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>201</xmin><ymin>179</ymin><xmax>211</xmax><ymax>201</ymax></bndbox></object>
</annotation>
