<annotation>
  <filename>h0101_MED.JPG</filename>
  <size><width>320</width><height>240</height><depth>3</depth></size>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>33</xmin><ymin>163</ymin><xmax>43</xmax><ymax>184</ymax></bndbox></object>
</annotation>
