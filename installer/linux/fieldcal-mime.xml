<?xml version="1.0" encoding="UTF-8"?>
<!-- FieldCal project files: HDF5 underneath, told apart from other HDF5 by their suffix. -->
<mime-info xmlns="http://www.freedesktop.org/standards/shared-mime-info">
  <mime-type type="application/x-fieldcal-project">
    <comment>FieldCal project</comment>
    <sub-class-of type="application/x-hdf"/>
    <generic-icon name="application-x-fieldcal-project"/>
    <glob pattern="*.fieldcal" weight="60"/>
  </mime-type>
</mime-info>
