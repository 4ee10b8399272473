<annotation>
  <filename>h0003_MED.JPG</filename>
  <size><width>320</width><height>240</height><depth>3</depth></size>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>57</xmin><ymin>139</ymin><xmax>12a</xmax><ymax>145</ymax></bndbox></object>
</annotation>
